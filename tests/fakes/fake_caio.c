/* A fake of Contec's libcaio.so (API-AIO(LNX)) for the test suite.
 *
 * Same prototypes as the functions the edge's Contec backend calls
 * (edge/hardware/contec.py, after Contec's API-AIO(LNX) reference and its caio.py).
 * Every call is recorded as one text line in a log the test reads (FakeCaioLog); the
 * analog inputs return what the test set (FakeCaioSetAi), the outputs are kept
 * (FakeCaioGetAo); any function can be made to fail with a given code
 * (FakeCaioFail("AioMultiAiEx", 20001, after, count)). Two devices, "AIO000" and "AIO001",
 * name FakeCaioAddDevice registers) with 16 inputs and 8 outputs each.
 *
 * Build: gcc -shared -fPIC -o libcaio.so fake_caio.c
 */
#include <stdio.h>
#include <string.h>

#define MAX_DEV 4
#define N_AI 16
#define N_AO 8
#define LOG_BYTES (8 << 20)  /* about 300k calls; later calls are counted, not logged */

static char names[MAX_DEV][64] = {"AIO000", "AIO001", "", ""};
static int open_[MAX_DEV];
static float ai[MAX_DEV][N_AI];
static float ao[MAX_DEV][N_AO];
static short ai_range[MAX_DEV][N_AI], ao_range[MAX_DEV], method[MAX_DEV], n_ch[MAX_DEV];
static char log_[LOG_BYTES];
static size_t log_len;
static long calls;
static char fail_fn[64];
static long fail_code, fail_after, fail_count;  /* fail fail_count calls of fail_fn (-1:
                                                   all) after fail_after calls */
static int record = 1;

static void note(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
#include <stdarg.h>
static void note(const char *fmt, ...) {
    calls++;
    if (!record || log_len + 128 >= LOG_BYTES) return;
    va_list ap;
    va_start(ap, fmt);
    log_len += (size_t)vsnprintf(log_ + log_len, LOG_BYTES - log_len, fmt, ap);
    va_end(ap);
    log_[log_len++] = '\n';
    log_[log_len] = 0;
}

static long failing(const char *fn) {
    if (fail_code == 0 || strcmp(fn, fail_fn) != 0) return 0;
    if (fail_after > 0) { fail_after--; return 0; }
    if (fail_count == 0) return 0;
    if (fail_count > 0) fail_count--;
    return fail_code;
}

static int valid(short id) { return id >= 0 && id < MAX_DEV && open_[id]; }

/* ---- the API-AIO(LNX) functions ---- */
long AioInit(char *DeviceName, short *Id) {
    note("AioInit %s", DeviceName);
    long e = failing("AioInit");
    if (e) return e;
    for (short i = 0; i < MAX_DEV; i++) {
        if (names[i][0] && strcmp(names[i], DeviceName) == 0) {
            open_[i] = 1; *Id = i; n_ch[i] = 1; return 0;
        }
    }
    return 10000;  /* AIO_ERR_DLL_DEVICE_NAME */
}
long AioExit(short Id) {
    note("AioExit %d", Id);
    long e = failing("AioExit");
    if (e) return e;
    if (!valid(Id)) return 10001;
    open_[Id] = 0;
    return 0;
}
long AioResetDevice(short Id) {
    note("AioResetDevice %d", Id);
    long e = failing("AioResetDevice");
    if (e) return e;
    if (!valid(Id)) return 10001;
    memset(ao[Id], 0, sizeof ao[Id]);
    return 0;
}
long AioGetErrorString(long ErrorCode, char *ErrorString) {
    note("AioGetErrorString %ld", ErrorCode);
    const char *text = "Unknown error";
    switch (ErrorCode) {
    case 0: text = "Normal completed"; break;
    case 7: text = "The device was removed (fake)"; break;
    case 10000: text = "Device name not registered in the configuration utility"; break;
    case 10001: text = "Invalid ID was specified"; break;
    case 10002: text = "Failed to call the driver"; break;
    case 20001: text = "Function cannot be used (fake)"; break;
    case 21401: text = "Specified range is not supported"; break;
    case 21402: text = "Channel number is out of range"; break;
    }
    strncpy(ErrorString, text, 255);
    ErrorString[255] = 0;
    return 0;
}
long AioGetAiMaxChannels(short Id, short *AiMaxChannels) {
    note("AioGetAiMaxChannels %d", Id);
    long e = failing("AioGetAiMaxChannels");
    if (e) return e;
    if (!valid(Id)) return 10001;
    *AiMaxChannels = method[Id] ? N_AI / 2 : N_AI;
    return 0;
}
long AioGetAoMaxChannels(short Id, short *AoMaxChannels) {
    note("AioGetAoMaxChannels %d", Id);
    long e = failing("AioGetAoMaxChannels");
    if (e) return e;
    if (!valid(Id)) return 10001;
    *AoMaxChannels = N_AO;
    return 0;
}
long AioSetAiInputMethod(short Id, short AiInputMethod) {
    note("AioSetAiInputMethod %d %d", Id, AiInputMethod);
    long e = failing("AioSetAiInputMethod");
    if (e) return e;
    if (!valid(Id)) return 10001;
    method[Id] = AiInputMethod;
    return 0;
}
long AioSetAiRangeAll(short Id, short AiRange) {
    note("AioSetAiRangeAll %d %d", Id, AiRange);
    long e = failing("AioSetAiRangeAll");
    if (e) return e;
    if (!valid(Id)) return 10001;
    for (int i = 0; i < N_AI; i++) ai_range[Id][i] = AiRange;
    return 0;
}
long AioSetAiRange(short Id, short AiChannel, short AiRange) {
    note("AioSetAiRange %d %d %d", Id, AiChannel, AiRange);
    long e = failing("AioSetAiRange");
    if (e) return e;
    if (!valid(Id)) return 10001;
    if (AiChannel < 0 || AiChannel >= N_AI) return 21402;
    ai_range[Id][AiChannel] = AiRange;
    return 0;
}
long AioSetAoRangeAll(short Id, short AoRange) {
    note("AioSetAoRangeAll %d %d", Id, AoRange);
    long e = failing("AioSetAoRangeAll");
    if (e) return e;
    if (!valid(Id)) return 10001;
    ao_range[Id] = AoRange;
    return 0;
}
long AioSetAiChannels(short Id, short AiChannels) {
    note("AioSetAiChannels %d %d", Id, AiChannels);
    long e = failing("AioSetAiChannels");
    if (e) return e;
    if (!valid(Id)) return 10001;
    if (AiChannels < 1 || AiChannels > N_AI) return 21402;
    n_ch[Id] = AiChannels;
    return 0;
}
long AioMultiAiEx(short Id, short AiChannels, float *AiData) {
    note("AioMultiAiEx %d %d", Id, AiChannels);
    long e = failing("AioMultiAiEx");
    if (e) return e;
    if (!valid(Id)) return 10001;
    if (AiChannels < 1 || AiChannels > N_AI) return 21402;
    for (int i = 0; i < AiChannels; i++) AiData[i] = ai[Id][i];
    return 0;
}
long AioSingleAoEx(short Id, short AoChannel, float AoData) {
    note("AioSingleAoEx %d %d %.4f", Id, AoChannel, AoData);
    long e = failing("AioSingleAoEx");
    if (e) return e;
    if (!valid(Id)) return 10001;
    if (AoChannel < 0 || AoChannel >= N_AO) return 21402;
    ao[Id][AoChannel] = AoData;
    return 0;
}

/* ---- the test's side ---- */
void FakeCaioReset(void) {
    memset(open_, 0, sizeof open_); memset(ai, 0, sizeof ai); memset(ao, 0, sizeof ao);
    memset(method, 0, sizeof method);
    log_len = 0; log_[0] = 0; calls = 0; fail_code = 0; fail_after = 0; fail_count = 0;
    fail_fn[0] = 0;
    record = 1;
}
void FakeCaioClearLog(void) { log_len = 0; log_[0] = 0; calls = 0; }
void FakeCaioRecord(int on) { record = on; }
const char *FakeCaioLog(void) { return log_; }
long FakeCaioCalls(void) { return calls; }
void FakeCaioFail(const char *fn, long code, long after, long count) {
    strncpy(fail_fn, fn, 63); fail_fn[63] = 0; fail_code = code; fail_after = after;
    fail_count = count;
}
void FakeCaioSetAi(short Id, short ch, float volts) {
    if (Id >= 0 && Id < MAX_DEV && ch >= 0 && ch < N_AI) ai[Id][ch] = volts;
}
float FakeCaioGetAo(short Id, short ch) {
    return (Id >= 0 && Id < MAX_DEV && ch >= 0 && ch < N_AO) ? ao[Id][ch] : -999.0f;
}
short FakeCaioGetMethod(short Id) { return method[Id]; }
short FakeCaioGetAiRange(short Id, short ch) { return ai_range[Id][ch]; }
short FakeCaioGetAoRange(short Id) { return ao_range[Id]; }
int FakeCaioIsOpen(short Id) { return valid(Id); }
int FakeCaioId(const char *name) {
    for (int i = 0; i < MAX_DEV; i++) if (strcmp(names[i], name) == 0) return i;
    return -1;
}
