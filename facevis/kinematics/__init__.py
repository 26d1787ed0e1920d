"""From marker trajectories to per-frame blend weights of the fitted scans.

Rigid fits, head motion, registration of the basis, the weight solvers, synthesis (BlendShapes), the
solve stage, via points.
May import: the core modules, facevis.io, facevis.landmarks and facevis.fit. Importing the package loads nothing;
import the module you need.
"""
