"""The conformance checks (collected by pytest with ``-p hil.conformance.plugin``)."""
