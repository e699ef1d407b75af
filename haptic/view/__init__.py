"""``haptic view``: a local, read-only web app over a dataset (and an evaluation report).

Layers: :mod:`.catalog` reads the dataset once (rows, findings, grasp details) through the
dataset package's readers; :mod:`.pages` turns those values into HTML (every text from a file
escaped, data for the scripts as inert JSON); :mod:`.server` serves the pages on 127.0.0.1;
:mod:`.static` writes the same pages into a folder. The page scripts and styles are package
data in ``haptic/view/static/`` (no request ever leaves the machine).
"""
