"""The self-contained 3-D viewer page: :mod:`.page` (builder), :mod:`.camera` (the orbit
camera shared with the page's JavaScript), :mod:`.colors` (strand colours shared with the
preview PNGs), :mod:`.mesh` (bust decimation); the template is ``viewer.html``."""
