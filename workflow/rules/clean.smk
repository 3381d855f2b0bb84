# Ingest and clean one capture (paper section 3.2): gaps, spikes, noise, label swaps and
# rigid head motion; one job per utterance, then the QC rows in one table.

# The files each sheet row names (default {utt}.c3d / {utt}.wav beside the sheet).
_CAPTURE_FILES = {
    kind: dict(zip(SESSION["utterance"], SESSION[kind])) if kind in SESSION else {} for kind in ("c3d", "wav")
}


def _capture_file(kind):
    """The capture file of one utterance, as a path (for params) and as an input.

    From a real capture folder, a file the sheet names but that is missing is left out of the
    inputs: the job then fails on its own with one line naming the sheet and the file, and
    `snakemake --keep-going` finishes every other utterance (a missing input would stop the
    whole DAG before any job runs).
    """

    def path(wildcards):
        return f"{CAPTURE}/{_CAPTURE_FILES[kind].get(wildcards.utt) or wildcards.utt + '.' + kind}"

    def needed(wildcards):
        p = path(wildcards)
        return p if config["capture"]["source"] == "simulate" or Path(p).is_file() else []

    return path, needed


_C3D_PATH, _C3D_INPUT = _capture_file("c3d")
_WAV_PATH, _WAV_INPUT = _capture_file("wav")


rule clean:
    input:
        c3d=_C3D_INPUT,
        wav=_WAV_INPUT,
        sheet=SHEET,
    output:
        track=f"{R}/tracks/{{utt}}.h5",
        audio=f"{R}/audio/{{utt}}.wav",
        qc=f"{R}/qc/{{utt}}.tsv",
        plot=f"{R}/qc/{{utt}}.png",
    params:
        config=CFG_PATH,
        c3d=_C3D_PATH,
        wav=_WAV_PATH,
        settings={"clean": config["clean"], "markers": config["markers"]},
    log:
        f"{LOGS}/clean/{{utt}}.log",
    benchmark:
        f"{BENCH}/clean/{{utt}}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "OMP_NUM_THREADS={threads} animepipe clean {params.c3d:q} {params.wav:q} --config {params.config:q} "
        "--sheet {input.sheet:q} --utterance {wildcards.utt:q} --track {output.track:q} "
        "--audio {output.audio:q} --qc {output.qc:q} --plot {output.plot:q} > {log:q} 2>&1"


rule qc_table:
    input:
        expand(f"{R}/qc/{{utt}}.tsv", utt=UTTS),
    output:
        f"{R}/qc/qc.tsv",
    log:
        f"{LOGS}/qc_table.log",
    benchmark:
        f"{BENCH}/qc_table.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    shell:
        "animepipe qc-table {input:q} -o {output:q} > {log:q} 2>&1"


add_targets(f"{R}/qc/qc.tsv")
