"""The Textual apps: the patient's (`exo-session`) and the therapist's (`exo-session therapist`).

Layout after harlequin: `patient_app.py` and `therapist_app.py` hold the App classes;
`messages.py` the Message classes and `handles.py` what the screens are given (the record,
the time, the clinician), both importing no screen, so nothing imports round a circle;
`components/` holds the screens and widgets with their .tcss files; the modules here without
textual in them (settings, guidance, charts, schedule data) are plain Python the
tests can use without a terminal. Only app/ may import textual.
"""
