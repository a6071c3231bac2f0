"""The main workstation side of the emulated lab: everything but the emulated devices (never imports hw_emulators).

Layers, each importing only from those before it: errors, wire, core, rt, io, experiment, nodes, faults, launch,
study, cli (docs/ARCHITECTURE.md; tests/test_import_rules.py checks it)."""
