"""Tests of flora.flow: RoI specs, relocation, tracking, lifting, the canonical frame, the generator."""
