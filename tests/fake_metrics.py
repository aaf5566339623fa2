"""Metrics that break their contract in their declarations, for the registry's tests."""


class BadDirection:
    name = "bad_direction"
    direction = 2
    label = "a score"
    needs = ()

    def score(self, pair):
        return 0.0


class BadNeeds(BadDirection):
    name = "bad_needs"
    direction = -1
    needs = ("pixels",)


class NoScore:
    name = "no_score"
    direction = -1
    label = "a score"
    needs = ()


class LandmarksOnly:
    """Keeps the contract, but needs landmarks, which a database need not store."""

    name = "landmarks_only"
    direction = -1
    label = "landmark distance (px)"
    needs = ("landmarks",)
    version = "0"

    def score(self, pair):
        pair.require(self.needs, self.name)
        return float(abs(pair.rec_landmarks - pair.syn_landmarks).mean())
