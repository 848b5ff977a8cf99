"""The viser web app: draws and controls; every algorithm lives in ``pipeline``."""
