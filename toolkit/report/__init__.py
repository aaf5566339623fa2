"""Reports: HTML and Markdown pages rendered from a results file alone, and contact sheets.

The renderers compute no result: everything they show is in ``results.json``.
"""
