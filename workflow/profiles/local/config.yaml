# Local profile: `snakemake --profile workflow/profiles/local`
cores: 2
keep-going: true
printshellcmds: false
rerun-triggers: [mtime, params, input, software-env, code]
