# Ingest and clean one capture (paper section 3.2): gaps, spikes, noise, label swaps and
# rigid head motion; one job per utterance, then the QC rows in one table.

# The files each sheet row names (default {utt}.c3d / {utt}.wav beside the sheet). From a real
# capture folder, a file the sheet names but that is missing is left out of the job's inputs:
# the job then fails on its own with one line naming the sheet and the file, and
# `snakemake --keep-going` finishes every other utterance (a missing input would stop the whole
# DAG before any job runs).
_CAPTURE_NAME = {kind: dict(zip(UTTS, SESSION[kind])) if kind in SESSION else {} for kind in ("c3d", "wav")}
_CAPTURE_PATH = {
    kind: {
        u: f"{CAPTURE}/{_CAPTURE_NAME[kind][u]}" if _CAPTURE_NAME[kind].get(u)
        else getattr(L, f"capture_{kind}")(u, capture=CAPTURE)
        for u in UTTS
    }
    for kind in ("c3d", "wav")
}
_CAPTURE_MADE_HERE = config["capture"]["source"] == "simulate"


rule clean:
    input:
        c3d=lambda w: (
            _CAPTURE_PATH["c3d"][w.utt]
            if _CAPTURE_MADE_HERE or Path(_CAPTURE_PATH["c3d"][w.utt]).is_file()
            else []
        ),
        wav=lambda w: (
            _CAPTURE_PATH["wav"][w.utt]
            if _CAPTURE_MADE_HERE or Path(_CAPTURE_PATH["wav"][w.utt]).is_file()
            else []
        ),
        sheet=SHEET,
    output:
        track=L.track(),
        audio=L.audio(),
        qc=L.qc(),
        plot=L.qc(ext="png"),
    params:
        config=CFG_PATH,
        c3d=lambda w: _CAPTURE_PATH["c3d"][w.utt],
        wav=lambda w: _CAPTURE_PATH["wav"][w.utt],
        settings={"clean": config["clean"], "markers": config["markers"]},
    conda:
        ENV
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
        expand(L.qc(), utt=UTTS),
    output:
        report(L.qc_table, caption="../report/qc.rst", category="Cleaning"),
    conda:
        ENV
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


add_targets(L.qc_table)


# The session as built: the sheet's usable rows (the ones planned above). The stages after
# cleaning read it instead of the capture folder's sheet, so that a bad row left out of the
# plan is left out of the database too.
rule session:
    input:
        SHEET,
    output:
        L.session,
    params:
        planned=" ".join(UTTS),  # a row that becomes usable (its file appears) re-plans and reruns
    conda:
        ENV
    log:
        f"{LOGS}/session.log",
    benchmark:
        f"{BENCH}/session.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    shell:
        "animepipe session {input:q} -o {output:q} > {log:q} 2>&1"
