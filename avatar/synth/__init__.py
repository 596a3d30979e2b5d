"""The synthetic subject generator (the embedded default subject) and its procedural motions.

Importing this package registers the dataset reader "synthetic" (avatar.io.readers).

- motion.py: procedural motions on the Anny rig (rotations [T,J,3], translation [T,3]).
- garment.py: garment layer on the body and pose-dependent wrinkles (the semi-rigid ground truth).
- appearance.py: procedural body texture, Lambertian shading, textured background.
- subject.py: SynthConfig, generate_subject(cfg) -> Frames with gt, reader "synthetic".
- visibility.py: covisible(), the pixels of a ground-truth flow seen in both frames.
"""

from avatar.synth.subject import SynthConfig, generate_subject, read_synthetic

__all__ = ["SynthConfig", "generate_subject", "read_synthetic"]
