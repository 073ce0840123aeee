"""Real human feedback for pbrl_jax (``--teacher human``): a SQLite label store (``store``), a
local labelling web page (``server``), query-pair videos (``video``), the learner with its
session off the device (``program``) and the host loop that stops it at each feedback session
(``loop``). Importing this package registers the feedback source ``"human"``. Host code."""

from pbrl_jax.feedback import FeedbackSource, register_feedback_source


@register_feedback_source("human")
class HumanSource(FeedbackSource):
    """A person in a browser: labels come from the host loop (``human.loop``), never from inside
    a compiled session, so this source cannot be traced."""

    def label(self, key, hp, q):
        raise NotImplementedError(
            "feedback.source='human' runs only through the human host loop (pbrl train --teacher human / "
            "pbrl_jax.train with one seed), not inside a compiled session or a sweep")
