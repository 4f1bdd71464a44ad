"""The simulated side of Chapter 4, which a robot never imports: the PyBullet DLO testbed, the
post task and its Ziegler-Nichols probes, the cleat task and its demonstration, and the
recording stage that writes the controller logs a real robot would.

The FT/FVT controllers, Ziegler-Nichols from a probe's response, the log reader, the analysis and
the stability check live one level up and import nothing from here."""
