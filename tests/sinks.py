"""A session sink for tests: keeps every sample and event in memory."""


class KeepSink:
    def __init__(self):
        self.samples, self.events = [], []

    def sample(self, sample):
        self.samples.append(sample)

    def event(self, event):
        self.events.append(event)
