"""The workstation process: wires its inputs (frames, velocities) to the tracker and the estimator."""
