"""Every VTK/PyVista image and video of facevis.

The shared scene (plotter, camera, actors, colour scales), scan renders, fit and error heatmaps, the
animation and comparison videos.
May import: the core modules, facevis.io, landmarks, fit, kinematics and evaluation. Importing the package
loads nothing; import the module you need.
"""
