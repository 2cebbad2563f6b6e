"""alice: onboard target-tracking controller of the ALiCE II line-crawling robot."""

__version__ = "0.1.0"
