"""Pure robot and sensor models: the PUMA 560, the two-link arm, encoders, ground truth."""
