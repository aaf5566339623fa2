"""The evaluation stage: the protocol that re-synthesises held-out recorded sequences, the
metrics that score them against their recordings, the statistics over sequences, and the
training of the selection weights (``toolkit compare``, ``toolkit train``).
"""
