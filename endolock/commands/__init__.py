"""One module per subcommand. Each defines ``add_parser(subparsers)``; the CLI discovers
them, so adding a command never means editing a shared list."""
