# Regression runs: the held-out metrics of synthesis, classification and emotion mapping in
# one table, compared with the reference table kept in the repository for this preset. The
# rule fails, naming the metric, when one is worse than its tolerance.

REGRESSION_REFERENCE = config["regression"].get("reference") or (
    f"config/reference/{config['capture']['preset']}.tsv"
    if config["capture"]["source"] == "simulate"
    else None
)
REGRESSION_SOURCES = {
    "synthesis": L.regression("heldout_metrics.tsv"),
    "classifier": L.classify("table1.tsv"),
}


if REGRESSION_REFERENCE:

    rule regress:
        input:
            unpack(lambda wc: REGRESSION_SOURCES),
            reference=REGRESSION_REFERENCE,
        output:
            table=report(L.regression("metrics.tsv"), caption="../report/metrics.rst", category="Regression"),
        params:
            sources=lambda wc, input: [input[k] for k in REGRESSION_SOURCES],
        conda:
            ENV
        log:
            f"{LOGS}/regress.log",
        benchmark:
            f"{BENCH}/regress.tsv"
        threads: 1
        resources:
            mem_mb=500,
            runtime=5,
        shell:
            "animepipe regress {params.sources:q} --reference {input.reference:q} "
            "-o {output.table:q} > {log:q} 2>&1"


if REGRESSION_REFERENCE and HELDOUT:
    add_targets(L.regression("metrics.tsv"))
