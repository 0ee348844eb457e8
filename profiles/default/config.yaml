# Default workflow profile (Snakemake reads it automatically from the working directory).
# A nightly batch goes on past a failed job and redoes jobs a killed run left incomplete.
keep-going: true
rerun-incomplete: true
printshellcmds: false
