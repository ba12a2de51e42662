"""The built-in detector's training and evaluation: frames rendered by the office simulator.

Above both the simulator and perception: this package imports ``hcviz.sim`` (worlds, dynamics,
patrol, renderer — the ground truth) and ``hcviz.perception.detector`` (the model, inference);
perception imports neither, so the run-time stage never sees ground truth.

* :mod:`hcviz.training.data`: training and evaluation frames and their labels;
* :mod:`hcviz.training.train`: ``train_detector`` (``hcviz train-detector``), calibration;
* :mod:`hcviz.training.evaluate`: AP and chair recall on held-out patrol viewpoints.
"""
