"""`apor view`: a local web app to browse an exported dataset and review its arrangements.

data.py (the dataset indexed by id), drawing.py (the room drawing), predictions.py (scores from
the project's scorer), pages.py and api.py (the handlers), app.py (the Starlette app and its
server), templates/ (Jinja2) and static/ (CSS, a little JS). The review store is apor.reviews.
"""
