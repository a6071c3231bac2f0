"""Pure controllers and trajectories: PID, RISE, the camera-motion plan, the target's paths, the 1 kHz stations."""
