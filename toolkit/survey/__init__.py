"""Subjective tests on a comparison: make the stimuli, serve them to raters, analyse the answers.

``make`` renders recorded and synthesised test sequences of a compare run into short clips and
writes a manifest (:mod:`toolkit.survey.make`, designs in :mod:`toolkit.survey.design`);
``server`` serves them to raters and ``store`` keeps the answers in SQLite; ``analysis``
computes the statistics and ``report`` renders them.
"""

from toolkit.survey.analysis import analyse, bradley_terry, wilson_interval
from toolkit.survey.clips import render_clip
from toolkit.survey.design import DESIGNS, build_design
from toolkit.survey.make import load_manifest, make_survey
from toolkit.survey.report import render_report
from toolkit.survey.server import SurveyServer, serve
from toolkit.survey.store import AnswerStore, Rejected

__all__ = ["DESIGNS", "AnswerStore", "Rejected", "SurveyServer", "analyse", "bradley_terry",
           "build_design", "load_manifest", "make_survey", "render_clip", "render_report",
           "serve", "wilson_interval"]
