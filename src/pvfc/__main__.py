"""``python -m pvfc``: the command line, as the ``pvfc`` script."""

from pvfc.cli import app

if __name__ == "__main__":
    app(prog_name="pvfc")
