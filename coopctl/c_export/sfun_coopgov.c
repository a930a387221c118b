/* sfun_coopgov.c -- a Level-2 C-MEX S-function around the exported governor (Simulink, dSpace RTI).
 *
 * NOT COMPILED OR TESTED: it needs MATLAB's simstruc.h, which the machine that
 * generated this folder does not have.  Build it in MATLAB from this folder's
 * parent with
 *     mex -I.. simulink/sfun_coopgov.c ../coopgov.c ../coopgov_model.c ../coopgov_table.c
 * (or run mex from simulink/ with -I..), and for dSpace add the same three
 * sources to the model's custom code / RTI build.
 *
 * Block: discrete, sample time = the exported governor period (coopgov_params.period).
 *   input 1  s (@NS@): measured state @STATE_NAMES@
 *   input 2  r (@NREF@): desired reference @REF_UNITS@
 *   output 1 v (@NREF@): applied reference @REF_UNITS@
 *   output 2 status (1): coopgov status code (see coopgov.h), -1 when the start was not admissible
 *   output 3 rollouts (1): predictions run in the last update
 * The first sample calls coopgov_init with the state read then (v0 = (@V0_TEXT@));
 * every later sample calls coopgov_update.  The governor state is kept in a
 * DWork vector of bytes (no malloc), one per block instance; coopgov_state
 * holds doubles, so the DWork buffer must be 8-byte aligned (Simulink's are).
 */
#define S_FUNCTION_NAME sfun_coopgov
#define S_FUNCTION_LEVEL 2

#include "simstruc.h"
#include "coopgov.h"

#define DW_STATE 0
#define DW_OUT 1

static void mdlInitializeSizes(SimStruct* S) {
  ssSetNumSFcnParams(S, 0);
  if (ssGetNumSFcnParams(S) != ssGetSFcnParamsCount(S)) return;
  ssSetNumContStates(S, 0);
  ssSetNumDiscStates(S, 0);
  if (!ssSetNumInputPorts(S, 2)) return;
  ssSetInputPortWidth(S, 0, COOPGOV_NS);
  ssSetInputPortWidth(S, 1, COOPGOV_NREF);
  ssSetInputPortDirectFeedThrough(S, 0, 1);
  ssSetInputPortDirectFeedThrough(S, 1, 1);
  ssSetInputPortRequiredContiguous(S, 0, 1);
  ssSetInputPortRequiredContiguous(S, 1, 1);
  if (!ssSetNumOutputPorts(S, 3)) return;
  ssSetOutputPortWidth(S, 0, COOPGOV_NREF);
  ssSetOutputPortWidth(S, 1, 1);
  ssSetOutputPortWidth(S, 2, 1);
  ssSetNumSampleTimes(S, 1);
  ssSetNumDWork(S, 2);
  ssSetDWorkWidth(S, DW_STATE, (int_T)coopgov_state_size());
  ssSetDWorkDataType(S, DW_STATE, SS_UINT8);
  ssSetDWorkWidth(S, DW_OUT, COOPGOV_NREF + 3);   /* v, status, rollouts, started */
  ssSetDWorkDataType(S, DW_OUT, SS_DOUBLE);
  ssSetOptions(S, SS_OPTION_EXCEPTION_FREE_CODE);
}

static void mdlInitializeSampleTimes(SimStruct* S) {
  ssSetSampleTime(S, 0, coopgov_params.period);
  ssSetOffsetTime(S, 0, 0.0);
}

#define MDL_START
static void mdlStart(SimStruct* S) {
  real_T* out = (real_T*)ssGetDWork(S, DW_OUT);
  int_T i;
  for (i = 0; i < COOPGOV_NREF + 3; ++i) out[i] = 0.0;
}

static void mdlOutputs(SimStruct* S, int_T tid) {
  coopgov_state* st = (coopgov_state*)ssGetDWork(S, DW_STATE);
  real_T* out = (real_T*)ssGetDWork(S, DW_OUT);
  const real_T* s = ssGetInputPortRealSignal(S, 0);
  const real_T* r = ssGetInputPortRealSignal(S, 1);
  real_T* v = ssGetOutputPortRealSignal(S, 0);
  double vv[COOPGOV_NREF];
  coopgov_info info;
  int status;
  (void)tid;
  if (ssIsMajorTimeStep(S) && ssIsSampleHit(S, 0, tid)) {
    if (out[COOPGOV_NREF + 2] == 0.0) {
      status = coopgov_init(st, NULL, s, vv);
      info.rollouts = 1;
      out[COOPGOV_NREF + 2] = 1.0;
    } else {
      status = coopgov_update(st, ssGetT(S), s, r, vv, &info);
    }
    out[0] = vv[0];
    out[1] = vv[1];
    out[COOPGOV_NREF] = status;
    out[COOPGOV_NREF + 1] = info.rollouts;
  }
  v[0] = out[0];
  v[1] = out[1];
  *ssGetOutputPortRealSignal(S, 1) = out[COOPGOV_NREF];
  *ssGetOutputPortRealSignal(S, 2) = out[COOPGOV_NREF + 1];
}

static void mdlTerminate(SimStruct* S) { (void)S; }

#ifdef MATLAB_MEX_FILE
#include "simulink.c"
#else
#include "cg_sfun.h"
#endif
