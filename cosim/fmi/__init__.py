"""FMI tooling that needs no co-simulation: unpacking FMUs safely (unpack), the platforms a binary
is built for and run on (platforms, pe, crossrun), building the package's FMUs from C (build),
raw FMI calls and the call-sequence conformance suite (calls, conformance), and validation
(validate). The bottom layer: it imports nothing else of cosim."""
