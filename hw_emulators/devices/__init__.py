"""One process per lab device (PUMA, two-link, camera) and the serial sender; each also runs in lockstep."""
