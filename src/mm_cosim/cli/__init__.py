"""The ``mm-cosim`` command line. Each subcommand lives in ``cmd_<name>.py`` and
exposes ``register(subparsers)``; :mod:`mm_cosim.cli.main` discovers them."""
