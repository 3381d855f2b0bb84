# animepipe: expressive speech-driven facial animation (Cao et al. 2005) as a Snakemake workflow.
# `snakemake --cores 2` runs the whole DAG on the demo corpus described by config/config.yaml.

import sys
from pathlib import Path

from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config/config.yaml"


validate(config, "data_schemas/config.schema.yaml")

# Jobs call the `animepipe` CLI of the environment Snakemake itself runs in.
shell.prefix(f'export PATH="{Path(sys.executable).parent}":"$PATH"; ')

CFG_PATH = "config/config.yaml"
R = config["results"]
LOGS = "logs"
BENCH = "benchmarks"


include: "workflow/rules/common.smk"
include: "workflow/rules/capture.smk"
include: "workflow/rules/align.smk"
include: "workflow/rules/graph.smk"
include: "workflow/rules/classify.smk"
include: "workflow/rules/emotion_map.smk"
include: "workflow/rules/synthesis.smk"


rule all:
    default_target: True
    input:
        all_targets,
