# A preview anyone can open (issue 21): per clip, one self-contained HTML page that plays the
# exported glTF (mesh, morph targets, weight and head animation) with the clip's audio in sync,
# from disk in any browser, fetching nothing (the three.js viewer, the glb and the audio are
# inlined: animepipe/preview). The report links it beside the clip's video.
# Which clips get one is up to the Snakefile: request {R}/clips/{clip}/preview.html.


rule preview:
    input:
        glb=L.clip("{clip}.glb"),
        audio=lambda wc: clip_audio(wc.clip),
    output:
        report(L.clip("preview.html"), caption="../report/preview.rst", category="Clips",
               subcategory="{clip}"),
    conda:
        ENV
    log:
        f"{LOGS}/preview/{{clip}}.log",
    benchmark:
        f"{BENCH}/preview/{{clip}}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    shell:
        "animepipe preview {input.glb:q} --audio {input.audio:q} --out {output:q} --title {wildcards.clip:q} "
        "> {log:q} 2>&1"
