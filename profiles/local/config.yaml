# Local workstation profile: snakemake --profile profiles/local all
cores: all
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
keep-going: true
