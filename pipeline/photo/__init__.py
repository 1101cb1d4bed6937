"""Photo preprocessing: face detection and alignment, hair mask, Gabor orientation,
luminance, and the debug sheet (``preprocess(image) -> HairInputs``)."""
