"""The simulator: worlds (terrain, obstacles), flights, rendered camera images, sensor logs and the
ground truth every stage is scored against. Never imported by the product stages."""
