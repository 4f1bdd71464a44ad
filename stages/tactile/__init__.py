"""Tactile directionality (Chapters 2-3): BioTac model, testbed, preprocessing, models."""
