"""From text to a talking-head video: the TTS front end, rendering into the background face,
and the pipeline that joins them to selection (``toolkit animate``).
"""
