"""Spriteworld (OCRL's four tasks): pymunk physics, OpenCV rendering with instance masks, scripted experts."""
