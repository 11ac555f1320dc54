"""Verification of the safety shield: specs with robustness values, adversarial manoeuvre
families, samplers and falsification campaigns.

This package is filled in by the verification work; it ships now so that the distribution's
layout is final.
"""
