"""cgvu: speech to sampled 3D body gestures, after "CGVU: Semantics-guided 3D Body Gesture
Synthesis" (Pang, Joo, Komura, Shiratori; GENEA Challenge 2020)."""

__version__ = "0.2.0"
