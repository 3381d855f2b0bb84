# Phoneme alignment and prosody features (paper section 4.1), one job per utterance: the
# phoneme table + TextGrid (pocketsphinx forced alignment of the session sheet's transcript,
# or an imported TextGrid with align.source: textgrid) and RASTA-PLP trajectories with as
# many frames as the cleaned track.

import json
import shlex


if config["align"].get("source") == "textgrid" and not config["align"].get("textgrid_dir"):
    raise ValueError("config align.source is 'textgrid' but align.textgrid_dir is not set")


rule align:
    input:
        unpack(align_inputs),
    output:
        phones=L.phones(),
        textgrid=L.phones(ext="TextGrid"),
        prosody=L.prosody(),
    params:
        config=CFG_PATH,
        # the stage's own settings, so that changing them reruns the alignments
        settings=json.dumps({"align": config["align"], "prosody": config["prosody"]}, sort_keys=True),
        # an empty transcript means phone recognition (with a warning in the log)
        transcript=lambda wc: str(TRANSCRIPT.get(wc.utt) or "").strip(),
        textgrid_in=lambda wc, input: (
            f"--textgrid-in {shlex.quote(input.textgrid)}" if "textgrid" in input.keys() else ""
        ),
    conda:
        ENV
    log:
        f"{LOGS}/align/{{utt}}.log",
    benchmark:
        f"{BENCH}/align/{{utt}}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "animepipe align --config {params.config:q} {input.audio:q} "
        "--transcript {params.transcript:q} --utterance {wildcards.utt:q} --track {input.track:q} "
        "{params.textgrid_in} --phones {output.phones:q} --textgrid {output.textgrid:q} "
        "--prosody {output.prosody:q} > {log:q} 2>&1"


add_targets(
    *expand(L.phones(), utt=UTTS),
    *expand(L.prosody(), utt=UTTS),
)
