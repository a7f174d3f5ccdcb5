"""
The report of a study: the pair values and their matrices (``values``), the aggregates of the tables (``summary``),
the paper's figures and budgets (``paper``), the shift correlations of the pairs (``shifts``), Markdown, CSV and HTML
(``render``), the plots (``panels``, ``figures``), and ``write_report``, which orchestrates them (``write``).
"""
