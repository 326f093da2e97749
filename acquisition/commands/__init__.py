"""One module per ``ddenrich`` subcommand: NAME, HELP, add_args(parser), run(args) -> int."""
