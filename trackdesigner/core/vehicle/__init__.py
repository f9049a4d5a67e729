"""The vehicle: ``params`` (presets with cited sources, limits), ``dynamics`` (rigid body,
rotors, drag; compiled), ``inner`` (attitude and body-rate loops, mixer; compiled) and
``flatness`` (desired acceleration -> thrust and attitude)."""
