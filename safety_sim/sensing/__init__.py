"""Sensing: depth point clouds and their planar bounding geometry."""
