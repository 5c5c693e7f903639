"""One module per `bladevib` subcommand: ``configure(parser)`` and ``run(args) -> int``."""
