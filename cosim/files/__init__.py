"""The files a user writes: system files (system), scenarios (scenario), and SSP packages for
other tools (ssp). Above the core, which they load into components and a Sampler."""
