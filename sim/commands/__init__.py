"""One module per ``tuav`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``."""
