"""Face landmarks in pictures: MediaPipe's face detector and 468-point face mesh, run by LiteRT.

The models are MediaPipe's own, shipped in ``models/`` with their Apache-2.0 licence; the runtime is the
``marks`` extra (``pip install "facevis[marks]"``).  Used by the automatic feature marks of the scans and
by the video landmarks.
May import: the core modules and facevis.io. Importing the package loads nothing; import the module you
need.
"""
