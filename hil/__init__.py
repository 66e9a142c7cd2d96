"""The virtual endoscope: plant, scene renderer, camera model and simulated drives."""
