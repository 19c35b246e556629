"""Device protocols: frame codecs shared by the hardware backend and the device twins."""
