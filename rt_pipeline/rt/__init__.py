"""Real-time primitives: clocks, the periodic loop and its statistics, the start/stop handshake, and the lockstep
runtime with its in-memory bus and serial line."""
