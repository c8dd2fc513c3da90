"""The tracking layer: the per-frame loop (mask propagation, segments, visibility), the
``PoseUpdater`` contract, reinit policies and sources, tracing records and the ICP updater."""
