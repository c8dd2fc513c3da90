"""The run layer: one sequence into a run directory. The updater registry, sequence plans,
run directories (status, resume) and failure-case inspection."""
