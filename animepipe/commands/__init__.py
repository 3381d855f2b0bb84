"""One module per CLI subcommand: argument parsing only, then one call into the package.

A module serving one subcommand defines ``add_arguments(parser)`` and ``run(args)``; a module
serving several defines ``add_arguments_<name>`` / ``run_<name>`` (dashes as underscores).
"""
