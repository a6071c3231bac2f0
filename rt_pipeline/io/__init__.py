"""Adapters to the outside world: the zenoh bus and its security, the serial link, frame sources, recordings."""
