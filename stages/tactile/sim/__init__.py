"""The simulated side of Chapters 2-3, which a robot never imports: the PyBullet testbed, the
skin's stick/slip, the BioTac model, the perturbation protocol, the recording stage that writes
the raw logs a real robot would, and the simulated presses the ICRA 2019 network is retrained on.

Everything a lab runs on its own recordings or robot (images, HMMs, CNN/MVE, real-time
estimation, the force network) lives one level up and imports nothing from here."""
