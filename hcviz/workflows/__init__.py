"""The workflows: the stages wired into what the CLI's commands, the app and the benchmarks run.

One module each: :mod:`~hcviz.workflows.sweeps` (which sweeps a run takes),
:mod:`~hcviz.workflows.process` (perception of a recording into its memory, a selection of sweeps
end to end), :mod:`~hcviz.workflows.follow` (a recording still being written),
:mod:`~hcviz.workflows.floor` (a floor of the shared memory read as one recording: the app's floor
source and the fleet read it), :mod:`~hcviz.workflows.fleet` (many recordings, one memory),
:mod:`~hcviz.workflows.cluster` (perception on Dask workers), :mod:`~hcviz.workflows.evaluate`
(scores against the ground truth), :mod:`~hcviz.workflows.experiment` (the paper's Section V,
random offices), :mod:`~hcviz.workflows.tune` (``hcviz tune`` over recordings; the search itself
is :mod:`hcviz.analysis.tuning`). Nothing here imports viser or the CLI.
"""
