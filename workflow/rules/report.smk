# Figures made only for the report (`snakemake --report results/report.html`).


rule report_figures:
    input:
        audio=L.audio(TRAIN[0]),
        phones=L.phones(TRAIN[0]),
        meta=L.clip("meta.json", SHOWCASE[0]),
    output:
        alignment=report(L.report("alignment.png"), caption="../report/alignment.rst", category="Alignment"),
        search=report(L.report("search_path.png"), caption="../report/search.rst", category="Synthesis"),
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


add_targets(L.report("alignment.png"), L.report("search_path.png"))
