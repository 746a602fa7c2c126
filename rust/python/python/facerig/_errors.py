"""The exceptions of facerig. Defined in Python so that each can have two bases: code
catching ``ValueError`` or ``OSError`` (as for any library) catches facerig's too, and
``FacerigError`` catches all of them. The native module raises these classes."""


class FacerigError(Exception):
    """Base class of every error facerig raises from the Rust core. The message is the
    CLI's (``facerig-usd`` prints it after ``error:``): it names the file, the place and
    what is wrong."""


class InputError(FacerigError, ValueError):
    """Malformed or unsuitable input: a broken mesh file, a scan not in the template's
    topology, an unknown method name, wrong array shapes, bad weights."""


class FileError(FacerigError, OSError):
    """A file or folder that cannot be read or written (missing, permissions, disk)."""
