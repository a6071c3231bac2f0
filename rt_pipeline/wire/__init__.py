"""Formats shared by every process and by the emulators: bus messages, key expressions, the serial velocity frame,
stream QoS, the velocity profile and the fault schedule. Pure: no I/O."""
