"""The end-user programs of facevis (installed as the package ``facevis_apps``)."""
