"""Spectral pipeline: calibration, acceptance-cone association, the 4D cloud and SAM.

numpy, and numba for the cone kernel (loaded on first use); submodules are imported on use
(`from prospect_flow.spectral.association import ConeAssociator`), nothing heavy happens at
package import.
"""
