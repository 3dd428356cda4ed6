# The evaluator: an actor that neither explores nor inserts. It watches the learner's weights,
# measures success on held-out workspaces whenever they advance, and exits 0 once it has
# evaluated the learner's final weights. A Job, not a Deployment: a Deployment would restart it
# after that clean exit and evaluate the final weights again, forever. A failure (say, the
# learner not reachable yet) is retried.
apiVersion: batch/v1
kind: Job
metadata:
  name: hwr-evaluator
  labels:
    app.kubernetes.io/name: hwr-evaluator
    app.kubernetes.io/component: evaluator
spec:
  backoffLimit: 10
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hwr-evaluator
        app.kubernetes.io/component: evaluator
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: evaluator
          image: hwr
          imagePullPolicy: IfNotPresent
          env:
            - name: HWR_CONFIG
              valueFrom:
                configMapKeyRef:
                  name: hwr-run
                  key: config
            - name: OMP_NUM_THREADS
              value: "1"
          args:
            - evaluate
            - --health-listen=0.0.0.0:8081
            - --learner=https://hwr-learner:50052
            - --config=/config/$(HWR_CONFIG)
            - --token-file=/secrets/token/token
            - --tls-ca=/secrets/tls/ca.crt
            # The root filesystem is read-only: the learning curve and summary go to the emptyDir.
            - --run-dir=/tmp/run
          ports:
            - name: health
              containerPort: 8081
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 8081
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /config
              readOnly: true
            - name: token
              mountPath: /secrets/token
              readOnly: true
            - name: tls
              mountPath: /secrets/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: hwr-configs
        - name: token
          secret:
            secretName: hwr-token
        - name: tls
          secret:
            secretName: hwr-tls
            items:
              - key: ca.crt
                path: ca.crt
        - name: tmp
          emptyDir: {}
