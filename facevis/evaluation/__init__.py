"""Where and how much the animation is wrong.

Marker error fields, geodesic distances, the VTK error filter, reference geometry of a session, the
camera model.
May import: the core modules, facevis.io, facevis.landmarks, facevis.fit and facevis.kinematics. Importing the package
loads nothing; import the module you need.
"""
