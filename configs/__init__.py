"""The recipes the library ships, as data: ``demo.yaml`` and ``demo-quick.yaml`` (``prgcn
demo``), ``lmo.yaml`` (the LM-O recipe) and ``studies/*.yaml`` (``prgcn study``).

The folder sits at the top of the repository, where a user copies a recipe from, and installs as
``prgcn_modules.configs`` (pyproject's ``package-dir``), so that the installed commands read
the same files; :func:`prgcn_modules.engine.recipes.recipe_path` finds one by name.
"""
