"""One module per `prinet` subcommand (see prinet.cli); each has HELP, EXAMPLES, add_arguments and run."""

__all__: list[str] = []
