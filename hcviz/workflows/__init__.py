"""The workflows: the stages wired into what the CLI's commands, the app and the benchmarks run.

One module each: :mod:`~hcviz.workflows.process` (perception of a recording into its memory, a
selection of sweeps end to end), :mod:`~hcviz.workflows.evaluate` (scores against the ground
truth), :mod:`~hcviz.workflows.experiment` (the paper's Section V, random offices),
:mod:`~hcviz.workflows.tune` (``hcviz tune`` over recordings), :mod:`~hcviz.workflows.cluster`
(perception on Dask workers). Nothing here imports viser or the CLI.
"""
