<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Kinds" instantiationToken="{5b0f1c3e-kinds}">
  <CoSimulation modelIdentifier="Kinds" canHandleVariableCommunicationStepSize="true"/>
  <TypeDefinitions>
    <EnumerationType name="Direction"><Item name="up" value="1"/><Item name="down" value="2"/></EnumerationType>
  </TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="t_end" valueReference="1" causality="parameter" variability="fixed" start="1e9"/>
    <Enumeration name="mode" valueReference="2" declaredType="Direction" causality="parameter" variability="fixed" start="1"/>
    <String name="label" valueReference="3" causality="parameter" variability="fixed"><Start value="kinds"/></String>
    <Float32 name="g32" valueReference="4" causality="input" start="1.5"/>
    <Float32 name="y32" valueReference="5" causality="output"/>
    <Int64 name="n_in" valueReference="6" causality="input" variability="discrete" start="0"/>
    <Int64 name="n_out" valueReference="7" causality="output" variability="discrete"/>
    <UInt8 name="b_in" valueReference="8" causality="input" variability="discrete" start="7"/>
    <UInt8 name="b_out" valueReference="9" causality="output" variability="discrete"/>
    <String name="text_in" valueReference="10" causality="input" variability="discrete"><Start value="abc"/></String>
    <String name="text_out" valueReference="11" causality="output" variability="discrete"/>
    <Binary name="blob_in" valueReference="12" causality="input" variability="discrete"><Start value="0102"/></Binary>
    <Binary name="blob_out" valueReference="13" causality="output" variability="discrete"/>
    <Float64 name="u" valueReference="14" causality="input" start="1 2 3"><Dimension start="3"/></Float64>
    <Float64 name="s" valueReference="15" causality="output" initial="exact" start="0 0 0"><Dimension start="3"/></Float64>
    <Float64 name="total" valueReference="16" causality="output"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="5" dependencies="4"/>
    <Output valueReference="7" dependencies="6"/>
    <Output valueReference="9" dependencies="8"/>
    <Output valueReference="11" dependencies="10"/>
    <Output valueReference="13" dependencies="12"/>
    <Output valueReference="15" dependencies=""/>
    <Output valueReference="16" dependencies=""/>
    <InitialUnknown valueReference="5" dependencies="4"/>
    <InitialUnknown valueReference="7" dependencies="6"/>
    <InitialUnknown valueReference="9" dependencies="8"/>
    <InitialUnknown valueReference="11" dependencies="3 10"/>
    <InitialUnknown valueReference="13" dependencies="12"/>
    <InitialUnknown valueReference="16" dependencies="15"/>
  </ModelStructure>
</fmiModelDescription>
