"""The front end that composes ``lp`` and ``pg``: command line, pipelines, LP-versus-PG validation.

``cli`` gathers the commands of ``commands`` (one module each); ``pipeline`` (PointBot) and
``learned_pipeline`` (HalfCheetah) run on the stage mechanism of ``stages``; ``agreement``
measures LP against policy gradient.

The rest of ``broil`` is the foundation that ``lp`` and ``pg`` build on and imports neither;
only this subpackage imports all three (held by the import-linter contracts in
``pyproject.toml``).
"""
