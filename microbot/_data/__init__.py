"""Package data (recipes, scenes, field tables, the Foxglove layout, the firmware sources).

In a wheel the top-level ``recipes/``, ``assets/`` and ``hw/`` folders of the source tree are installed here as
``microbot._data.recipes``, ``microbot._data.assets`` and ``microbot._data.hw`` (``pyproject.toml``'s package-dir
mapping); in a source checkout they are read where they are. Use :mod:`microbot.files.resources` to find them.
"""
