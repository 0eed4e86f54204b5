"""One module per ``econav`` subcommand (see :data:`econav.cli.COMMANDS`)."""
