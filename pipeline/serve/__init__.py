"""``hdhair serve``: the local web app. One page (``static/``) to upload a portrait, watch
each stage, fix the hair mask and run again, turn the strands in 3-D and download the files;
an API the page and scripts use (:mod:`.app`); worker processes running ``pipeline.run``
(:mod:`.workers`) behind a bounded queue (:mod:`.service`); one folder per run, written
all-or-nothing (:mod:`.store`); uploads checked before decoding (:mod:`.uploads`).
Needs the optional extra ``[serve]`` (Starlette, uvicorn, python-multipart)."""
