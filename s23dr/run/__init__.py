"""Methods over many rows: the streaming ``runner`` (an order-preserving worker pool, the time guard,
one result per row), a method's ``passes`` over many scenes (for the evaluator and the sweep), and the
threshold ``sweep`` (the paper's Figs. 3-4; the retrain recipe's tune step)."""
