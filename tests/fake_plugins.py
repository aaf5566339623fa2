"""Plugins that break their contract, for the registry's tests."""


class Misnamed:
    name = "other"  # the entry point calls it 'misnamed'

    def fit(self, images):
        return self

    def transform(self, images):
        return images

    def get_params(self, deep=True):
        return {}
