# animepipe: expressive speech-driven facial animation (Cao et al. 2005) as a Snakemake workflow.
# `snakemake --cores 2` runs the whole DAG on the demo corpus described by config/config.yaml.

import json
import sys
from pathlib import Path

import yaml

from snakemake.utils import min_version, validate

from animepipe.atomic import write_text
from animepipe.config import validate as validate_config
from animepipe.errors import InputError
from animepipe.layout import Layout

min_version("9.0")


configfile: "config/config.yaml"


# One line naming the bad key and its section (snakemake's validate prints the whole schema).
try:
    validate_config(config, "config", source=", ".join(map(str, workflow.configfiles)) or "config")
except InputError as exc:
    sys.exit(f"error: {exc}")

# Jobs call the `animepipe` CLI of the environment Snakemake itself runs in.
shell.prefix(f'export PATH="{Path(sys.executable).parent}":"$PATH"; ')

R = config["results"]
#: the results folder's paths (animepipe.layout): the rules ask it instead of spelling them
L = Layout(R)
LOGS = config["logs"]
BENCH = config["benchmarks"]

# The effective config (config file + --config overrides, defaults filled), which the stages
# read. Rewritten only when it changes, so its mtime triggers nothing; reruns after a change
# come from each rule's own config section in its params.
CFG_PATH = L.config
_cfg_yaml = yaml.safe_dump(json.loads(json.dumps(config)), sort_keys=True)
_cfg_text = f"# effective config of the last run: written by the Snakefile\n{_cfg_yaml}"
if not Path(CFG_PATH).exists() or Path(CFG_PATH).read_text() != _cfg_text:
    write_text(CFG_PATH, _cfg_text)


include: "workflow/rules/common.smk"
include: "workflow/rules/capture.smk"
include: "workflow/rules/clean.smk"
include: "workflow/rules/align.smk"
include: "workflow/rules/graph.smk"
include: "workflow/rules/classify.smk"
include: "workflow/rules/emotion_map.smk"
include: "workflow/rules/synthesis.smk"
include: "workflow/rules/render.smk"
include: "workflow/rules/export.smk"
include: "workflow/rules/preview.smk"
include: "workflow/rules/regression.smk"
include: "workflow/rules/video.smk"


# Rendered and exported: every batch clip (the demo sentences) and the first held-out takes.
SHOWCASE = CLIPS + [f"heldout-{u}" for u in HELDOUT[: config["render"].get("heldout_clips", 2)]]
add_targets(
    *expand(L.clip("clip.mp4"), clip=SHOWCASE),
    *expand(L.clip("arkit.csv"), clip=SHOWCASE),
    *expand(L.clip("preview.html"), clip=SHOWCASE),
)


include: "workflow/rules/report.smk"


report: "workflow/report/workflow.rst"


rule all:
    default_target: True
    input:
        all_targets,
