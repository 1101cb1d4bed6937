"""The main job (``pipeline.run``): photo -> fields -> strands -> files, report, previews."""
