# Ingest and clean one capture (paper section 3.2): gaps, spikes, noise, label swaps and
# rigid head motion; one job per utterance, then the QC rows in one table.


rule clean:
    input:
        c3d=f"{CAPTURE}/{{utt}}.c3d",
        wav=f"{CAPTURE}/{{utt}}.wav",
        sheet=SHEET,
    output:
        track=f"{R}/tracks/{{utt}}.h5",
        audio=f"{R}/audio/{{utt}}.wav",
        qc=f"{R}/qc/{{utt}}.tsv",
        plot=f"{R}/qc/{{utt}}.png",
    params:
        config=CFG_PATH,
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
        "OMP_NUM_THREADS={threads} animepipe clean {input.c3d:q} {input.wav:q} --config {params.config:q} "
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
