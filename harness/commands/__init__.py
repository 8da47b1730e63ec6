"""One module per subcommand: `add_parser(subparsers)` registers it, `main(args)` runs it."""
