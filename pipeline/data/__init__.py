"""Training data: the reference bust, the procedural hairstyle generator, sample building
(``hdhair synth``), the dataset reader and the contact sheet."""
