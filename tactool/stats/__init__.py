"""Gate statistics, dataset statistics, figures and the HTML report."""
