# Emotion classification from speech (paper section 6): the SVM on the 16 kHz utterance audio
# of the clean stage, trained on the training split; and the paper's Table I on all utterances.


rule classify_fit:
    input:
        sheet=SHEET,
        audio=expand(f"{R}/audio/{{utt}}.wav", utt=TRAIN),
    output:
        model=f"{R}/models/svm.h5",
    params:
        settings=settings("classify", "seed"),
        config=CFG_PATH,
        audio_dir=lambda wc, input: str(Path(input.audio[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/classify_fit.log",
    benchmark:
        f"{BENCH}/classify_fit.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=15,
    shell:
        "OMP_NUM_THREADS={threads} animepipe classify-fit --config {params.config:q} --sheet {input.sheet:q} "
        "--audio-dir {params.audio_dir:q} -o {output.model:q} > {log:q} 2>&1"


rule table1:
    input:
        sheet=SHEET,
        audio=expand(f"{R}/audio/{{utt}}.wav", utt=UTTS),
    output:
        table=f"{R}/classify/table1.tsv",
        plot=report(f"{R}/classify/table1.png", caption="../report/table1.rst", category="Emotion classifier"),
        confusion=f"{R}/classify/confusion.tsv",
        confusion_plot=report(f"{R}/classify/confusion.png", caption="../report/confusion.rst",
                              category="Emotion classifier"),
    params:
        settings=settings("classify", "seed"),
        config=CFG_PATH,
        audio_dir=lambda wc, input: str(Path(input.audio[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/table1.log",
    benchmark:
        f"{BENCH}/table1.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=20,
    shell:
        "OMP_NUM_THREADS={threads} animepipe table1 --config {params.config:q} --sheet {input.sheet:q} "
        "--audio-dir {params.audio_dir:q} -o {output.table:q} --plot {output.plot:q} "
        "--confusion {output.confusion:q} > {log:q} 2>&1"


add_targets(
    f"{R}/models/svm.h5",
    f"{R}/classify/table1.tsv",
    f"{R}/classify/table1.png",
    f"{R}/classify/confusion.tsv",
    f"{R}/classify/confusion.png",
)
