"""One module per `pic` subcommand.

Each module defines ``register(subparsers)``, which adds its parser and sets
``func`` (a callable taking the parsed args and returning an exit status) with
``parser.set_defaults(func=...)``.  ``app.cli`` discovers the modules, so adding
a command means adding a file here.
"""
