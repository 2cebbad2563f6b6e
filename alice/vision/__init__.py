"""Vision: camera sources, grey + decimation, SSD and grey-level locators (SPEC §1).

Frames come in through a ``Camera`` (``OpenCvCamera`` for devices, files and streams;
``alice.sim.sim_camera.SimCamera`` for rendered scenes); a ``Locator`` turns each frame into
a ``Target`` in processed-image pixels.
"""
