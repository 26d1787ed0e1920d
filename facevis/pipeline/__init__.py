"""The run of a whole session, its figures and its report.

Validation of every input before the first stage, the stages in order, the figures of a run,
report.json and report.html.
May import: every layer of facevis except facevis.speaker; nothing in facevis imports it. Importing
the package loads nothing; import the module you need.
"""
