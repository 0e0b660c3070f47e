"""Pieces of SB3 off-policy algorithms that are not specific to SAP."""
