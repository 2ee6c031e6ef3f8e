"""The experiment catalogue, one module per experiment family (assembled into ``EXPERIMENTS`` by
:mod:`sb3_pointcloud.experiments.configs`)."""
