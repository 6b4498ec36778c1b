"""The bottom floor's guarded input and output, below every layer that uses them.

* :mod:`pvfc.safeio.atomic` — atomic file writes (a temporary name beside the target,
  then ``os.replace``), and whether a process that left a file is alive;
* :mod:`pvfc.safeio.render` — user values quoted in messages, bounded in length and work;
* :mod:`pvfc.safeio.safe_yaml` — a strict, bounded YAML loader and dumper for untrusted
  scenario text.

They import nothing of pvfc but each other (layer 0 of ``tests/test_layers.py::LAYERS``),
so the schema, the loop, the result writer, the figures and the CLI share them without
an import running up a layer.
"""
