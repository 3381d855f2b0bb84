"""One module per CLI subcommand: argument parsing only, then one call into the package.

A module serving one subcommand defines ``add_arguments(parser)`` and ``run(args)``; a module
serving several defines ``add_arguments_<name>`` / ``run_<name>`` (dashes as underscores).
"""


#: figures that are run times: printed (the rule's log) but kept out of the stats file, so
#: that two runs of the same input give byte-identical results folders
TIMINGS = ("seconds", "render_fps", "mapping_ms_per_frame", "solve_ms_per_frame")


def print_stats(stats: dict, path=None) -> None:
    """Print a stage's figures as one JSON line; with ``path``, write them there (atomically)
    without the run times (:data:`TIMINGS`)."""
    import json

    from animepipe.atomic import write_text

    if path:
        write_text(path, json.dumps({k: v for k, v in stats.items() if k not in TIMINGS}) + "\n")
    print(json.dumps(stats))
