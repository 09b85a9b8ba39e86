# Configuration shared by the API and the workers (services/settings.py; each key is ABSTAND_<field>).
# Redis and S3-compatible storage are yours to provide: point the URLs at them.
apiVersion: v1
kind: ConfigMap
metadata:
  name: abstand-config
  labels: {app.kubernetes.io/name: abstand}
data:
  ABSTAND_BROKER_URL: redis://redis:6379/0
  ABSTAND_QUEUE: abstand
  ABSTAND_STORAGE_URL: s3://abstand/prod
  ABSTAND_S3_ENDPOINT_URL: http://minio:9000
  ABSTAND_S3_PUBLIC_ENDPOINT_URL: https://s3.example.com
  ABSTAND_S3_REGION: us-east-1
  ABSTAND_PRESIGN_EXPIRES: "3600"
  ABSTAND_MAX_UPLOAD_BYTES: "536870912"
  # The visibility timeout must exceed the hard limit (checked at start).
  ABSTAND_SOFT_TIME_LIMIT: "1800"
  ABSTAND_HARD_TIME_LIMIT: "1860"
  ABSTAND_VISIBILITY_TIMEOUT: "3600"
  ABSTAND_HEARTBEAT_INTERVAL: "5"
  ABSTAND_HEARTBEAT_TIMEOUT: "30"
  ABSTAND_WATCHDOG_INTERVAL: "10"
  ABSTAND_MAX_DELIVERIES: "3"
  ABSTAND_STORAGE_ATTEMPTS: "4"
  ABSTAND_STORAGE_BACKOFF: "1.0"
  ABSTAND_PROGRESS_INTERVAL: "0.5"
  ABSTAND_WEBHOOK_ATTEMPTS: "5"
  ABSTAND_WEBHOOK_BACKOFF: "2.0"
  ABSTAND_WEBHOOK_TIMEOUT: "10"
---
# Secrets: replace every value (or create the Secret from your vault and delete this one).
apiVersion: v1
kind: Secret
metadata:
  name: abstand-secrets
  labels: {app.kubernetes.io/name: abstand}
type: Opaque
stringData:
  ABSTAND_S3_ACCESS_KEY_ID: change-me
  ABSTAND_S3_SECRET_ACCESS_KEY: change-me-to-a-long-secret
  ABSTAND_API_KEYS: change-me-key-for-line-1:line-1,change-me-key-for-mes:mes
  ABSTAND_WEBHOOK_SECRET: change-me-to-a-long-webhook-secret
  # The results index: a PostgreSQL database the API and every worker share: the StatefulSet of
  # postgres.yaml (its Service and its Secret's user, password and database), or a managed one.
  ABSTAND_DATABASE_URL: postgresql+psycopg://abstand:change-me@postgres:5432/abstand
