"""One module per CLI subcommand: argument parsing only, then one call into the package.

A module serving one subcommand defines ``add_arguments(parser)`` and ``run(args)``; a module
serving several defines ``add_arguments_<name>`` / ``run_<name>`` (dashes as underscores).
"""


def print_stats(stats: dict, path=None) -> None:
    """Print a stage's figures as one JSON line; with ``path``, write the same line there (atomically)."""
    import json

    from animepipe.atomic import write_text

    text = json.dumps(stats)
    if path:
        write_text(path, text + "\n")
    print(text)
