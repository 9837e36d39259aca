"""The subcommands of ``nerfhub``, one module each (``add_parser`` and ``run``; cli/main.py
lists them). Their top level imports only the standard library, ``nerfhub.errors`` and
``nerfhub.cli.options``: each ``run`` imports the library it calls."""
