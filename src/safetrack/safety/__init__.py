"""Safety: connectivity (lambda_2 and its gradient) and the CBF-QP filter."""
