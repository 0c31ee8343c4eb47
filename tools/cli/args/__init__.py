"""The arguments of every ``seeker`` command: one light module per command (HELP and
``configure(parser)``; argparse and python-can's bus options only), so that ``seeker --help``,
a command's ``--help`` and an argument error load no arm model, schema or planner. The command
itself (``tools.cli.<command>.run``) is imported only when it runs."""
