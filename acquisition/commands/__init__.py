"""One module per ``ddenrich`` subcommand: ``add_args(parser)``, ``run(args) -> int`` and optionally
``DESCRIPTION``; its name and one-line help are in ``ddenrich.acquisition.cli.COMMANDS``."""
