# Figures made only for the report (`snakemake --report results/report.html`).


rule report_figures:
    input:
        audio=f"{R}/audio/{TRAIN[0]}.wav",
        phones=f"{R}/phones/{TRAIN[0]}.parquet",
        meta=f"{R}/clips/{SHOWCASE[0]}/meta.json",
    output:
        alignment=report(f"{R}/report/alignment.png", caption="../report/alignment.rst", category="Alignment"),
        search=report(f"{R}/report/search_path.png", caption="../report/search.rst", category="Synthesis"),
    conda:
        ENV
    log:
        f"{LOGS}/report_figures.log",
    benchmark:
        f"{BENCH}/report_figures.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    shell:
        "animepipe report-figures --audio {input.audio:q} --phones {input.phones:q} "
        "--clip-meta {input.meta:q} --alignment-png {output.alignment:q} "
        "--search-png {output.search:q} > {log:q} 2>&1"


add_targets(f"{R}/report/alignment.png", f"{R}/report/search_path.png")
