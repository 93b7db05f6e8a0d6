"""One module per `prinet` subcommand (see prinet.cli)."""
