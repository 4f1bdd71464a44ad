"""Tension-driven manipulation of deformable linear objects (Chapter 4)."""
