"""ambguard: condition monitoring and automatic re-levitation for rotors on active magnetic bearings."""

__version__ = "0.1.0"
