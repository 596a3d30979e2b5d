# Default workflow profile: Snakemake reads it on every run from this repository (no --profile needed).
# An output left incomplete by a hard kill (kill -9, out of memory, power loss) is rerun without a flag.
# A hard kill also leaves Snakemake's lock behind: `snakemake --unlock` once, then the same command again.
rerun-incomplete: true
