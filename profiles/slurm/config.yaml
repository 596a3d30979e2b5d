# SLURM cluster profile (needs the snakemake-executor-plugin-slurm package):
#   snakemake --profile profiles/slurm all
executor: slurm
jobs: 50
rerun-incomplete: true
show-failed-logs: true
keep-going: true
latency-wait: 60
default-resources:
  mem_mb: 16000
  runtime: 240
