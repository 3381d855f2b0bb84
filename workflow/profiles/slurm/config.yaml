# Snakemake profile for a SLURM cluster (snakemake-executor-plugin-slurm).
#   snakemake --profile workflow/profiles/slurm [targets]
# Resources (mem_mb, runtime, threads) come from the rules; nothing cluster-specific lives in them.
executor: slurm
jobs: 16
latency-wait: 30
keep-going: true
printshellcmds: true
# Without slurmdbd (accounting off) sacct never reports jobs as finished: poll with squeue.
# MinJobAge in slurm.conf must be at least three times the first status-check delay.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 20
slurm-no-account: true
slurm-keep-successful-logs: false
slurm-logdir: logs/slurm
default-resources:
  mem_mb: 2000
  runtime: 30
# Each SLURM job starts a whole Snakemake process (6-12 s): run the many small per-utterance
# jobs of one stage together.
groups:
  clean: per_utt
  align: per_utt
group-components:
  per_utt: 16
