# Lip-sync synthesis (paper sections 4.2-4.3) and the held-out regression (issue 6):
# smoothing cut-offs and baselines learned from the database, one synthesis job per held-out
# utterance and per batch clip, and the regression table against the recorded motion.
# A clip's files are update() outputs: Snakemake keeps the last good clip while a rerun runs
# and restores it when the rerun fails (a corrupt new WAV does not lose the earlier result).

import shlex

from animepipe.capture.simulate.corpus import demo_clips as _demo_clips
from animepipe.database.manifest import emotion_classifier_record
from animepipe.synthesis.batch import batch_table
from animepipe.synthesis.params import SynthesisParams
from animepipe.synthesis.synthesize import database_files

BATCH_SHEET = config["batch"].get("sheet") or L.demo("clips.tsv", capture=CAPTURE)
BATCH = batch_table(
    sheet=config["batch"].get("sheet"),
    default_sheet=BATCH_SHEET,
    demo_clips=(
        [c[0] for c in _demo_clips(config["capture"]["preset"])]
        if config["capture"]["source"] == "simulate"
        else []
    ),
)
CLIPS = list(BATCH["clip"])
BATCH_AUDIO = dict(zip(BATCH["clip"], BATCH["audio"]))
# What a synthesis job reads: the database, plus the optional models once their rules exist.
# The learned lip refinement (animepipe.synthesis.refine, synthesis.refine.enabled): fitted once per database.
REFINE = SynthesisParams.from_config(config, whole=True).refine.enabled and bool(TRAIN)
# The models a synthesis job applies; the manifest (rule manifest) describes exactly these.
DB_MODELS = lambda: database_files(
    R, emotion_maps=rules.has("emotion_map"), classifier=rules.has("classify_fit"), refiner=REFINE
)
SYNTH_DB = lambda wc: {**DB_MODELS(), "manifest": f"{R}/manifest.json"}


rule smoother:
    input:
        nodes=L.db("nodes"),
        curves=L.db("curves"),
    output:
        smoother=L.db("smoother"),
    params:
        settings=settings("synthesis"),
        config=CFG_PATH,
        db=lambda wc, input: str(Path(input.nodes).parents[1]),
    conda:
        ENV
    log:
        f"{LOGS}/smoother.log",
    benchmark:
        f"{BENCH}/smoother.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "animepipe smoother-fit --config {params.config:q} --db {params.db:q} "
        "-o {output.smoother:q} > {log:q} 2>&1"


rule manifest:
    input:
        unpack(lambda wc: DB_MODELS()),
    output:
        manifest=f"{R}/manifest.json",
    params:
        # the stages that build the database; render/export settings ride along in the
        # manifest's config without re-running every clip when they change
        settings=settings(*(k for k in config if k not in ("render", "export", "batch", "regression",
                                                         "results", "logs", "benchmarks"))),
        config=CFG_PATH,
        # the shipped real-speech emotion model the manifest records (package data, not a file
        # of the results): a new one re-describes the database and re-synthesizes its clips
        emotion_model=(emotion_classifier_record(config) or {}).get("sha256"),
        db=lambda wc, input: str(Path(input.model).parents[1]),
        files=lambda wc, input: " ".join({"svm": "classifier"}.get(k, k) for k in input.keys()),
    conda:
        ENV
    log:
        f"{LOGS}/manifest.log",
    benchmark:
        f"{BENCH}/manifest.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    shell:
        "animepipe manifest --config {params.config:q} --db {params.db:q} --files {params.files} "
        "-o {output.manifest:q} > {log:q} 2>&1"


rule refine_fit:
    input:
        unpack(lambda wc: database_files(R)),
        sheet=L.session,
        audio=expand(L.audio(), utt=TRAIN),
        phones=expand(L.phones(), utt=TRAIN),
        tracks=expand(database_track(), utt=TRAIN),
    output:
        refiner=L.db("refiner"),
    params:
        settings=settings("synthesis", "align", "prosody", "seed"),
        config=CFG_PATH,
        db=lambda wc, input: str(Path(input.model).parents[1]),
        tracks_dir=lambda wc, input: str(Path(input.tracks[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/refine_fit.log",
    benchmark:
        f"{BENCH}/refine_fit.tsv"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} animepipe refine-fit --config {params.config:q} --db {params.db:q} "
        "--sheet {input.sheet:q} --tracks-dir {params.tracks_dir:q} -o {output.refiner:q} > {log:q} 2>&1"


rule baselines:
    input:
        sheet=L.session,
        model=L.db("model"),
        tracks=expand(database_track(), utt=TRAIN),
        phones=expand(L.phones(), utt=TRAIN),
        prosody=expand(L.prosody(), utt=TRAIN),
    output:
        baselines=L.db("baselines"),
    params:
        settings=settings("synthesis"),
        config=CFG_PATH,
        db=lambda wc, input: str(Path(input.model).parents[1]),
        tracks_dir=lambda wc, input: str(Path(input.tracks[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/baselines.log",
    benchmark:
        f"{BENCH}/baselines.tsv"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=15,
    shell:
        "OMP_NUM_THREADS={threads} animepipe baselines-fit --config {params.config:q} --db {params.db:q} "
        "--sheet {input.sheet:q} --tracks-dir {params.tracks_dir:q} -o {output.baselines:q} > {log:q} 2>&1"


rule synthesize_heldout:
    input:
        unpack(SYNTH_DB),
        audio=L.audio(),
        phones=L.phones(),
    output:
        motion=update(L.clip("motion.h5", "heldout-{utt}")),
        c3d=update(L.clip("motion.c3d", "heldout-{utt}")),
        meta=update(L.clip("meta.json", "heldout-{utt}")),
    params:
        settings=settings("synthesis", "seed"),
        config=CFG_PATH,
        db=lambda wc, input: str(Path(input.model).parents[1]),
        outdir=L.clip_dir("heldout-{utt}"),
        emotion=lambda wc: EMOTION[wc.utt],
    conda:
        ENV
    log:
        f"{LOGS}/synthesize/heldout-{{utt}}.log",
    benchmark:
        f"{BENCH}/synthesize/heldout-{{utt}}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "OMP_NUM_THREADS={threads} animepipe synthesize {input.audio:q} --phones {input.phones:q} "
        "--emotion {params.emotion:q} --name {wildcards.utt:q} --db {params.db:q} "
        "--config {params.config:q} -o {params.outdir:q} > {log:q} 2>&1"


# batch.chunk_clips = 0: one job (one process) per clip. N > 0: one job per chunk of N clips,
# one process that opens the database once and synthesizes them one after another
# (`animepipe synthesize --sheet S --clips ...`), so that a cluster job synthesizes many clips;
# the per-clip outputs are the same either way, and each chunk's result table lists its clips.
# A chunk's job runs its clips `threads` at a time in worker processes (`--jobs`; 1 by default,
# raise it with e.g. `snakemake --set-threads synthesize_batch_chunk0=8`).
CHUNK = int(config["batch"].get("chunk_clips") or 0)
CHUNKS = [CLIPS[i : i + CHUNK] for i in range(0, len(CLIPS), CHUNK)] if CHUNK else []

if not CHUNK:

    rule synthesize_batch:
        input:
            unpack(SYNTH_DB),
            sheet=BATCH_SHEET,
            audio=lambda wc: BATCH_AUDIO[wc.clip],
        output:
            motion=update(L.clip("motion.h5")),
            c3d=update(L.clip("motion.c3d")),
            meta=update(L.clip("meta.json")),
        wildcard_constraints:
            clip=r"(?!heldout-)[A-Za-z0-9][A-Za-z0-9_.-]*",
        params:
            settings=settings("synthesis", "seed"),
            config=CFG_PATH,
            db=lambda wc, input: str(Path(input.model).parents[1]),
            outdir=L.clip_dir(),
        conda:
            ENV
        log:
            f"{LOGS}/synthesize/{{clip}}.log",
        benchmark:
            f"{BENCH}/synthesize/{{clip}}.tsv"
        threads: 1
        resources:
            mem_mb=2000,
            runtime=10,
        shell:
            "OMP_NUM_THREADS={threads} animepipe synthesize {input.audio:q} --sheet {input.sheet:q} "
            "--clip {wildcards.clip:q} --db {params.db:q} --config {params.config:q} "
            "-o {params.outdir:q} > {log:q} 2>&1"

for _k, _chunk in enumerate(CHUNKS):

    rule:
        name:
            f"synthesize_batch_chunk{_k}"
        input:
            unpack(SYNTH_DB),
            sheet=BATCH_SHEET,
            audio=[BATCH_AUDIO[c] for c in _chunk],
        output:
            motion=[L.clip("motion.h5", c) for c in _chunk],
            c3d=[L.clip("motion.c3d", c) for c in _chunk],
            meta=[L.clip("meta.json", c) for c in _chunk],
            table=L.clip_dir(f"batch-chunk{_k}.tsv"),
        params:
            settings=settings("synthesis", "seed"),
            config=CFG_PATH,
            db=lambda wc, input: str(Path(input.model).parents[1]),
            outdir=lambda wc, output: str(Path(output.table).parent),
            clips=" ".join(shlex.quote(c) for c in _chunk),
        conda:
            ENV
        log:
            f"{LOGS}/synthesize/batch-chunk{_k}.log",
        benchmark:
            f"{BENCH}/synthesize/batch-chunk{_k}.tsv"
        threads: 1
        resources:
            mem_mb=2000,
            runtime=10 + 2 * len(_chunk),
        shell:
            "OMP_NUM_THREADS=1 animepipe synthesize --sheet {input.sheet:q} --clips {params.clips} "
            "--jobs {threads} --db {params.db:q} --config {params.config:q} -o {params.outdir:q} "
            "--table {output.table:q} "
            "> {log:q} 2>&1"


rule evaluate:
    input:
        sheet=L.session,
        model=L.db("model"),
        baselines=L.db("baselines"),
        tracks=expand(L.track(), utt=HELDOUT),
        phones=expand(L.phones(), utt=HELDOUT),
        prosody=expand(L.prosody(), utt=HELDOUT),
        clips=expand(L.clip("motion.h5", "heldout-{utt}"), utt=HELDOUT),
    output:
        table=L.regression("heldout.tsv"),
        plot=report(L.regression("heldout.png"), caption="../report/heldout.rst", category="Regression"),
        metrics=L.regression("heldout_metrics.tsv"),
    params:
        settings=settings("synthesis"),
        config=CFG_PATH,
        db=lambda wc, input: str(Path(input.model).parents[1]),
        heldout=HELDOUT,
    conda:
        ENV
    log:
        f"{LOGS}/evaluate.log",
    benchmark:
        f"{BENCH}/evaluate.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    shell:
        "animepipe evaluate --config {params.config:q} --db {params.db:q} --sheet {input.sheet:q} "
        "--heldout {params.heldout:q} --baselines {input.baselines:q} -o {output.table:q} "
        "--plot {output.plot:q} --metrics {output.metrics:q} > {log:q} 2>&1"


if HELDOUT:
    add_targets(L.regression("heldout.tsv"), L.regression("heldout.png"), L.regression("heldout_metrics.tsv"))
add_targets(*expand(L.clip("motion.h5"), clip=CLIPS))
