"""Each command's arguments and the checks they pass before the command imports its app (torch, the simulator):
``microbot.commands.main`` parses with ``add_arguments(parser)``, runs ``check(args)`` (``microbot.preflight``,
``microbot.files.folders``), and only then imports ``microbot.commands.<name>`` to run it. So ``--help`` and a bad
argument answer in well under a second."""
