/* The FMI log callbacks every agvfmu C host shares (the bench's tracker and loop hosts, the
 * tests' closed-loop host): one line on stderr per message, "[instance] status N category: text".
 * Include after the FMI headers, with HOST_FMI set to 2 or 3. */
#ifndef AGV_HOST_LOG_H
#define AGV_HOST_LOG_H

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#if HOST_FMI == 2
static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] status %d %s: ", name ? name : "fmu", (int)status, category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}
static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};
#else
static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                        fmi3String message) {
    fprintf(stderr, "[%s] status %d %s: %s\n", env ? (const char *)env : "fmu", (int)status,
            category ? category : "", message ? message : "");
}
#endif

#endif
