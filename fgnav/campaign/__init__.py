"""Monte Carlo campaigns on dask.distributed: dispersed runs (:mod:`~fgnav.campaign.dispersions`), one run as
a pure function (:mod:`~fgnav.campaign.run`), the scheduler side (:mod:`~fgnav.campaign.engine`), the
statistics over runs (:mod:`~fgnav.campaign.statistics`), the error budget (:mod:`~fgnav.campaign.budget`)
and the report (:mod:`~fgnav.campaign.report`)."""
