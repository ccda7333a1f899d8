"""Holds ``sitecustomize.py``: put this folder on PYTHONPATH so other tools see the ODIN dialect.

(A package only so the file ships with the distribution; nothing imports it as ``odin_fc...site``.)
"""
