"""Files in and out: scans, markers, audio, video, tables and the session manifest.

Echo and range-image scans, textures, C3D/TRC/CSV markers, WAV audio, video, the weight and pose
tables, session.toml.
May import: the core modules (facevis.errors, conventions, files, progress) only. Importing the
package loads nothing; import the module you need.
"""
