"""Reports: HTML and Markdown pages rendered from a results file alone, with videos of the
selections it stores, and contact sheets.

The renderers compute no result: everything they show is in ``results.json`` (the videos
are its stored selections rendered from the database it names).
"""
