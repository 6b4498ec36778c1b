"""``python -m pvfc``: the command line, as the ``pvfc`` script."""

from pvfc.cli import main

if __name__ == "__main__":
    main()
