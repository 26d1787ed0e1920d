"""One generic mesh fitted to every scan by feature morphing.

Feature marks, the generic mesh, the feature morph, the radial sampler, the VTK filters, the fit
stage, fit quality.
May import: the core modules, facevis.io and facevis.landmarks. Importing the package loads nothing; import the module
you need.
"""
