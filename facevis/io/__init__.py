"""Files in and out: scans, markers, audio, video, tables and the session manifest.

Echo and range-image scans, textures, C3D/TRC/CSV markers, WAV audio, video, the weight and pose
tables, session.toml.  One module per file format, each naming its page in ``docs/formats``:
``scan`` (the in-memory scan), ``echo``, ``rangeimage``, ``texture``, ``scans`` (scan files by
extension, meshes), ``readers`` (scans as VTK sources), ``markers`` (a package: ``core``, ``c3d``,
``trc``, ``csv``, ``text``), ``audio``, ``video``, ``tables``, ``annotations``, ``reference`` and
``session``.
May import: the core modules (facevis.errors, conventions, files, progress) and other io modules
only. Importing the package loads nothing; import the module you need.
"""
