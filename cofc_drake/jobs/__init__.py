"""The jobs, written once against `cofc_drake.experiment.Experiment`: the report of an
experiment's responses (`report`), Monte Carlo sweeps (`sweep`), Table I (`table1`) and
the Appendix's measurement (`appendix`). Only ``diagrams/cli.py`` knows the experiments."""
