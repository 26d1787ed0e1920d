"""Every matplotlib figure of facevis, in one style.

The style, time series (waveform, weights, marker errors), fit quality, error scatter, via points.
May import: every layer below it (core, io, landmarks, fit, kinematics, evaluation, render). Importing the
package loads nothing; import the module you need.
"""
