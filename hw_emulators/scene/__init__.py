"""Pure scene: where the experiment sits on the table, and the rendering of what the camera sees."""
