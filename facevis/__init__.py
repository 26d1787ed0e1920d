"""facevis: speech-synchronized 3D face animation from kinematic data.

A re-creation of Kuratate et al., "Facial Animation based on 3D Kinematics"
(ATR, 1998), as VTK pipelines with numpy kernels.  Importing facevis loads no
rendering, video or GUI code; those modules load on first use.
"""

from ._version import __version__
from .errors import FacevisError, FileFormatError, InputError
from .io.scan import CylindricalScan

__all__ = ["CylindricalScan", "FacevisError", "FileFormatError", "InputError", "__version__"]
