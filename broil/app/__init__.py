"""The front end that composes ``lp`` and ``pg``: command line, pipeline, LP-versus-PG validation.

The rest of ``broil`` is the foundation that ``lp`` and ``pg`` build on and imports neither;
only this subpackage imports all three (held by the import-linter contracts in
``pyproject.toml``).
"""
