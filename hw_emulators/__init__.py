"""The emulated lab devices (the real lab has none of this): robot models, their controllers, the rendered scene,
the lab's layout, and one process per device. Imports from rt_pipeline only its errors, wire and rt layers."""
