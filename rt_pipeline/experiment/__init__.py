"""From an experiment config to objects: the TOML loader and its dataclasses, observer gains, the estimator
factory, the tracker settings."""
