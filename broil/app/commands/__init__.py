"""The ``broil`` commands, one module each (``broil.app.cli`` gathers them).

Each module has ``add_parser(subparsers)``, which adds its command, flags and help to the
``broil`` parser, and ``run(args)``, which carries the parsed command out and returns the
exit status (a ``ValueError`` it raises becomes one line on stderr, ``broil.app.cli.main``).
``broil.app.commands.common`` holds what several commands share.
"""
