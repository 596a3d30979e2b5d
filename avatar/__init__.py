"""JacobianAvatar: animatable avatars from one monocular video."""

__version__ = "0.1.0"
