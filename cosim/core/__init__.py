"""The co-simulation core: the component interface (component), FMUs as components (fmu), input
tables (source), the joints' limits (joints), names of ports and FMI functions (names), the
Sampler that steps them in port order (master) and its compiled cycle (native), the results
(results, resultfiles, plots) and the cycle's measurements (measures).

Imports point down: names and component at the bottom, master above fmu, source and native;
nothing here imports the files, robot, studies or command-line layers."""
